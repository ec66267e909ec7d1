"""The one node framework of hilc: every node is a :class:`HilcNode` started by :func:`main`.

* :class:`NodeSpec`: a node's name, configuration, help and executor, declared once;
* parameters declared from the typed configuration (descriptors, ranges, read-only),
  unknown ones refused (:mod:`.parameters`);
* ``--help`` generated from the same specification and the protocol (:mod:`.cli`);
* one exit-code convention (:data:`EXIT_OK`, :data:`EXIT_FAILURE`, :data:`EXIT_CONFIG`),
  one executor choice (:func:`make_executor`), one ``main()`` shape (:func:`main`);
* diagnostics with the levels of ``diagnostic_msgs`` (:mod:`.diagnostics`);
* lifecycle-managed nodes: their state is the graph's readiness.
"""

from .diagnostics import ERROR, OK, STALE, WARN, Counters, Diagnostics, Status
from .executor import guarded, make_executor, spin
from .node import EXIT_CONFIG, EXIT_FAILURE, EXIT_OK, STOP, HilcNode, main
from .spec import FrameworkParams, NodeSpec

__all__ = [
    "ERROR",
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_OK",
    "OK",
    "STALE",
    "STOP",
    "WARN",
    "Counters",
    "Diagnostics",
    "FrameworkParams",
    "HilcNode",
    "NodeSpec",
    "Status",
    "guarded",
    "main",
    "make_executor",
    "spin",
]
