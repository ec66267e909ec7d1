# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""The node skeleton of every hilc node: a lifecycle node with a typed configuration.

A :class:`HilcNode` is an ``rclpy.lifecycle.Node`` (as ros2_control's controllers are
managed nodes): its lifecycle state is how the graph shows readiness, and a lifecycle
manager may drive it. By default (``autostart``) it configures and activates itself at
start, so ``ros2 run`` needs no manager.

* construction: declare and validate the parameters (:mod:`.parameters`); an invalid or
  unknown parameter is a :class:`~hilc_core.config.ConfigError` naming it;
* ``configure``: build the node's objects and ROS entities (subclasses: :meth:`configure`);
* ``activate`` / ``deactivate``: start and stop doing the node's job (:meth:`activate`,
  :meth:`deactivate`);
* ``cleanup`` / ``shutdown`` / the end of the process: release resources (:meth:`close`).

:func:`main` is the one ``main()`` shape of rclpy's Jazzy examples: init, spin,
KeyboardInterrupt and ExternalShutdownException, destroy, try_shutdown.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any, ClassVar

import rclpy
from hilc_core.config import ConfigError
from hilc_core.params import CommonParams
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.parameter import Parameter
from rclpy.utilities import try_shutdown

from ..protocol.labels import RunToken
from ..protocol.network import configure_ros_network
from . import cli
from .diagnostics import Diagnostics
from .executor import make_executor, spin
from .spec import NodeSpec

_RCLError: type[Exception] = _rclpy.RCLError
#: Set by SIGINT and SIGTERM: the node's loops end, and the process shuts down cleanly.
STOP = threading.Event()
EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = cli.EXIT_OK, cli.EXIT_FAILURE, cli.EXIT_CONFIG
#: Longest time a node process may take from the end of its spin to its exit [s]: well
#: inside the orchestrator's SIGINT grace (``hilc_experiment.orchestrate.STOP_GRACE_S``).
TEARDOWN_DEADLINE_S = 6.0


class HilcNode(LifecycleNode):
    """Base class of the hilc nodes (see the module docstring).

    Subclasses set :attr:`SPEC` and override the hooks :meth:`configure`,
    :meth:`activate`, :meth:`deactivate` and :meth:`close`.

    Attributes
    ----------
    common
        The shared ``/**`` configuration.
    config
        The node's own configuration (an instance of ``SPEC.config``).
    autostart
        Whether :func:`main` configures and activates the node at start.
    token
        The run's token (``run_token``): what the node acts on must carry it, what it
        publishes is signed with it (docs/SECURITY.md).
    diagnostics
        The node's /diagnostics publisher.

    Raises
    ------
    ConfigError
        From the constructor: a parameter is invalid or unknown.
    """

    SPEC: ClassVar[NodeSpec]

    def __init__(self, **kwargs: Any) -> None:
        overrides = list(kwargs.pop("parameter_overrides", []))
        # The type-description service is one more entity in every executor iteration.
        overrides.append(Parameter("start_type_description_service", value=False))
        super().__init__(
            self.SPEC.name,
            parameter_overrides=overrides,
            automatically_declare_parameters_from_overrides=True,
            **kwargs,
        )
        from .parameters import declare_configuration

        common, config, framework = declare_configuration(self, self.SPEC)
        self.common: CommonParams = common
        self.config: Any = config
        self.autostart = framework.autostart
        self.token = RunToken(framework.run_token)
        self.log = self.get_logger()
        self.diagnostics = Diagnostics(self, ",".join(common.joint_names))
        self._active = False
        #: Why the last configure failed (a ConfigError's message), or None.
        self.failure: str | None = None

    # ------------------------------------------------------------------ hooks
    def configure(self) -> None:
        """Build the node's objects and ROS entities (may raise ConfigError)."""

    def activate(self) -> None:
        """Start doing the node's job."""

    def deactivate(self) -> None:
        """Stop doing the node's job (e.g. the controller commands zero torque)."""

    def close(self) -> None:
        """Release what the node holds (an open bag, a state lock); idempotent."""

    def run(self, executor: Executor) -> None:
        """Spin until shutdown (the controller's real-time mode runs its loop here)."""
        spin(self, executor, STOP)

    @property
    def stopping(self) -> bool:
        """Whether the process was asked to stop (SIGINT, SIGTERM) or rclpy shut down."""
        return STOP.is_set() or not self.context.ok()

    @property
    def active(self) -> bool:
        """Whether the node is in the lifecycle's active state."""
        return self._active

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except ConfigError as exc:
            self.failure = str(exc)
            self.log.error(f"cannot configure: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.failure = None
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result: TransitionCallbackReturn = super().on_activate(state)
        self._active = True
        self.activate()
        self.diagnostics.publish()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self.deactivate()
        self.diagnostics.publish()
        result: TransitionCallbackReturn = super().on_deactivate(state)
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._active:
            self._active = False
            self.deactivate()
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def start(self) -> None:
        """Configure and activate (what ``autostart`` does).

        Raises
        ------
        ConfigError
            If configuring failed (the message says why).
        """
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ConfigError(self.failure or "configure failed")
        self.trigger_activate()


def main(node_class: type[HilcNode], argv: Sequence[str] | None = None) -> int:
    """The life of a node process; returns its exit code.

    ``--help`` is answered before ROS starts. DDS stays on loopback unless the user chose
    otherwise. SIGINT and SIGTERM (what an orchestrator sends) stop the node cleanly.
    An invalid configuration (a bad parameter file, an unknown or out-of-range parameter,
    a state it cannot use) is one line on stderr and exit code 2; no traceback.

    As a console script (``argv`` None) the process ends here, once stdout and stderr are
    flushed (``os._exit``): by then the node has released all it holds (its bags closed,
    the node destroyed, rclpy shut down), and what would follow, the interpreter's and the
    C++ libraries' exit-time teardown, once kept a recorder alive 10 s after SIGINT in a
    suite run (SIGTERM then found the default handler that teardown restores and killed
    it, failing the run). The teardown before it has a deadline too
    (:data:`TEARDOWN_DEADLINE_S`): past it, every thread's traceback goes to stderr and
    the process exits with code 1.
    """
    code = _life(node_class, argv)
    if argv is None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _life(node_class: type[HilcNode], argv: Sequence[str] | None) -> int:
    spec = node_class.SPEC
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        ros_args = cli.parse(spec, args)
    except ConfigError as exc:
        return cli.fail(spec.name, "invalid configuration", exc)
    configure_ros_network()
    try:
        rclpy.init(args=[spec.name, *ros_args])
    except _RCLError as exc:  # what the checks of cli.parse do not foresee
        return cli.fail(spec.name, "invalid ROS arguments", _rcl_cause(exc))
    # SIGINT and SIGTERM ask the spin loop to end; rclpy shuts down after it, never in the
    # middle of a callback. Neither a KeyboardInterrupt (raised between any two bytecodes,
    # it can land inside a message's constructor while rclpy converts a message: pybind11
    # reports "Unable to convert function return value to a Python type") nor a shutdown
    # from the handler (a callback's next publish would find its context invalid) can then
    # end the node uncleanly.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: STOP.set())
    node: HilcNode | None = None
    code = EXIT_OK
    try:
        node = node_class()
        if node.autostart:
            node.start()
        node.run(make_executor(spec.hot_path, node.context))
    except (ConfigError, ParameterException) as exc:
        code = cli.fail(spec.name, "invalid configuration", exc)
    except ValueError as exc:
        if node is not None:
            raise
        # rclpy declaring an override it cannot type (an empty list given by a route the
        # checks do not see)
        code = cli.fail(spec.name, "invalid configuration", exc)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if argv is None:  # a process of its own: a hang below must not outlive the deadline
            faulthandler.dump_traceback_later(TEARDOWN_DEADLINE_S, exit=True)
        if node is not None:
            node.close()
            node.destroy_node()
        try_shutdown()
        faulthandler.cancel_dump_traceback_later()
    return code


def _rcl_cause(exc: Exception) -> str:
    """rcl's message without its source locations (``, at /project/src/...``)."""
    return str(exc).split(", at /", 1)[0]


__all__ = [
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_OK",
    "STOP",
    "TEARDOWN_DEADLINE_S",
    "HilcNode",
    "main",
]
