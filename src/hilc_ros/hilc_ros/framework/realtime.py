"""The ROS parts of the hardened 1 kHz loops of the controller and joint_sim.

* :class:`SampleWaiter`: block (GIL released, no executor, no spinning) until a
  subscription has a message, or a timeout, or :meth:`SampleWaiter.wake`; then take the
  newest message. Uses rclpy's semi-public ``_rclpy.WaitSet`` (see its caveats).
* :class:`RealtimeLoop`: the building blocks of :mod:`hilc_core.realtime` (absolute
  sleeps, scheduling, garbage collection, tick records; re-exported here) put together
  as both nodes' loops use them;
* :func:`hot_path_node`: the executor-less companion node that holds the loop's
  subscription, so that no executor ever takes a hot-path message.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from hilc_core.params import RealtimeParams
from hilc_core.realtime import (
    AbsoluteSleeper,
    RealtimeReport,
    RealtimeWarning,
    TickRecorder,
    allocation_probe,
    configure_realtime,
    gc_paused,
)

__all__ = [
    "AbsoluteSleeper",
    "RealtimeLoop",
    "RealtimeParams",
    "RealtimeReport",
    "RealtimeWarning",
    "SampleWaiter",
    "TickRecorder",
    "allocation_probe",
    "configure_realtime",
    "gc_paused",
    "hot_path_node",
]


# ----------------------------------------------------------------------------- waiting for a sample
class SampleWaiter:
    """Block until one subscription has a message, without an executor and without spinning.

    Holds one ``rcl`` wait set with the subscription and a private guard condition for
    :meth:`wake`. :meth:`wait` releases the GIL while it blocks in ``rcl_wait`` (the DDS
    wakes it when a sample arrives). The subscription must not also be spun by an
    executor while the waiter is used (the executor would take the samples).

    Parameters
    ----------
    subscription
        An ``rclpy.subscription.Subscription`` (``raw=True`` for serialized messages).
    context
        The rclpy context of the subscription's node.

    Notes
    -----
    Uses ``rclpy.impl.implementation_singleton.rclpy_implementation`` (``_rclpy``): its
    ``WaitSet``, ``GuardCondition`` and ``Subscription.take_message`` are what rclpy's
    own executors call, but not public API; checked with rclpy 7.1.5 (Jazzy, pip wheels).
    The wait set must be refilled before every wait (rcl clears the entries that were
    not ready; waiting again on a cleared set crashes the process in this version).
    """

    def __init__(self, subscription: Any, context: Any) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._sub = subscription
        self._handle = subscription.handle
        self._msg_type = subscription.msg_type
        self._raw = bool(subscription.raw)
        self._context = context
        # Keep the handles alive (rclpy's "with handle" use count) while the waiter exists.
        self._handle.__enter__()
        context.handle.__enter__()
        self._guard = _rclpy.GuardCondition(context.handle)
        self._guard.__enter__()
        self._ws = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
        self._closed = False
        self.taken = 0
        self.dropped = 0
        #: When rmw received the newest message taken [ns, system clock] (0: unknown).
        self.received_ns = 0

    def wait(self, timeout_ns: int) -> bool:
        """Block until a message is ready, :meth:`wake` is called, or ``timeout_ns`` passed.

        Parameters
        ----------
        timeout_ns
            Longest wait [ns]; 0 polls, negative waits forever.

        Returns
        -------
        bool
            True if the subscription has a message to take.
        """
        ws = self._ws
        ws.clear_entities()
        ws.add_subscription(self._handle)
        ws.add_guard_condition(self._guard)
        ws.wait(timeout_ns)
        return bool(ws.is_ready("subscription", 0))

    def take_newest(self) -> Any:
        """Take every pending message and return the newest (None if there was none).

        Older pending messages are counted in :attr:`dropped`. With ``raw=True`` the
        message is its serialized ``bytes``.
        """
        take = self._handle.take_message
        newest = None
        while True:
            got = take(self._msg_type, self._raw)
            if got is None:
                break
            if newest is not None:
                self.dropped += 1
            newest = got[0]
            self.taken += 1
        return newest

    def take_into(self, pending: list[Any], limit: int) -> int:
        """Take the pending messages, oldest first, into ``pending`` (cleared first); at
        most ``limit``, older ones beyond it counted in :attr:`dropped`.

        For a loop that must see every sample (a controller's state, stepped once per
        sample, stays that of the samples it was stepped with) even when it answers only
        the newest.

        Returns
        -------
        int
            How many were taken into ``pending``.
        """
        take = self._handle.take_message
        pending.clear()
        while True:
            got = take(self._msg_type, self._raw)
            if got is None:
                break
            self.taken += 1
            if len(pending) >= limit:
                pending.pop(0)
                self.dropped += 1
            pending.append(got[0])
            self.received_ns = got[1].get("received_timestamp", 0)
        return len(pending)

    def wake(self) -> None:
        """Make a current or the next :meth:`wait` return (from any thread)."""
        self._guard.trigger_guard_condition()

    def close(self) -> None:
        """Release the wait set and the handles."""
        if self._closed:
            return
        self._closed = True
        self._guard.__exit__(None, None, None)
        self._context.handle.__exit__(None, None, None)
        self._handle.__exit__(None, None, None)


# ----------------------------------------------------------------------------- the loop
class RealtimeLoop:
    """The hardened 1 kHz loop of a node: what the controller and joint_sim share.

    One per node in real-time mode. :meth:`harden` applies the configured measures once
    (at configure); :meth:`trial` brackets a trial (tick record reset, garbage collection
    paused); :meth:`sleep_until` and :attr:`ticks` are the per-tick calls; :meth:`serve`
    lets the node's executor handle its services and timers between two deadlines.

    Parameters
    ----------
    params
        The node's ``realtime.*`` parameters.
    period_ns
        The loop's period [ns].
    capacity
        Ticks recorded (see :class:`TickRecorder`).
    ring
        Keep the last ``capacity`` ticks rather than the first.
    """

    def __init__(
        self, params: RealtimeParams, period_ns: int, capacity: int, ring: bool = False
    ) -> None:
        self.params = params
        self.period_ns = period_ns
        self.sleeper = AbsoluteSleeper()
        self.ticks = TickRecorder(capacity, period_ns, ring)
        self.report: RealtimeReport | None = None

    def harden(self, warn: Callable[[str], object]) -> RealtimeReport:
        """Apply priority, affinity and memory locking to the whole process (its DDS
        threads included: they carry every sample); ``warn`` gets what was not applied."""
        p = self.params
        self.report = configure_realtime(
            p.priority or None,
            set(p.cpus) or None,
            p.lock_memory,
            scope="process",
            timer_slack_ns=1,
            warn=warn,
        )
        return self.report

    @contextmanager
    def trial(self) -> Iterator[None]:
        """One trial: the tick record restarts; no garbage collection until it ends."""
        self.ticks.reset()
        if self.params.gc_off:
            with gc_paused():
                yield
        else:
            yield

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep to an absolute deadline (``time.monotonic_ns`` base); see AbsoluteSleeper."""
        return self.sleeper.sleep_until(deadline_ns)

    @staticmethod
    def serve(executor: Any, events: int = 2) -> None:
        """Let ``executor`` handle up to ``events`` pending callbacks without waiting."""
        for _ in range(events):
            executor.spin_once(timeout_sec=0.0)


def hot_path_node(node: Any) -> Any:
    """An executor-less companion of ``node`` for the subscriptions of its 1 kHz loop.

    Named ``<name>_rt`` in the node's namespace; it takes no command-line arguments (a
    ``__node`` remapping would give both the same name) and no parameter services. Topic
    names given to it must be resolved with ``node.resolve_topic_name`` so that the
    user's remappings of the node apply.
    """
    import rclpy
    from rclpy.parameter import Parameter

    return rclpy.create_node(
        f"{node.get_name()}_rt",
        namespace=node.get_namespace(),
        context=node.context,
        use_global_arguments=False,
        start_parameter_services=False,
        enable_rosout=False,
        parameter_overrides=[
            Parameter("start_type_description_service", value=False)  # type: ignore[no-untyped-call]
        ],
    )
