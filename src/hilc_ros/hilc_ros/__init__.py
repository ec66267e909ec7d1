"""hilc_ros: what a robot runs with hilc.

* :mod:`hilc_ros.protocol`: names, QoS, labels, stamps, messages, the serialized fast path;
* :mod:`hilc_ros.framework`: the node skeleton every node is built on;
* :mod:`hilc_ros.bag`: trial bags, written and read;
* :mod:`hilc_ros.controller`, :mod:`hilc_ros.recorder`, :mod:`hilc_ros.learner`: the nodes.

Importing any of it keeps DDS discovery on loopback unless the user chose otherwise.
"""

from .protocol import configure_ros_network

configure_ros_network()

from .bag import BagError, read_trial, write_trial  # noqa: E402
from .controller import ControllerNode, ControllerParams  # noqa: E402
from .framework import HilcNode, NodeSpec  # noqa: E402
from .learner import LearnerNode, LearnerParams, LearnerSession  # noqa: E402
from .protocol import MessageError  # noqa: E402
from .recorder import RecorderNode, RecorderParams  # noqa: E402

__version__ = "0.2.0"

__all__ = [
    "BagError",
    "ControllerNode",
    "ControllerParams",
    "HilcNode",
    "LearnerNode",
    "LearnerParams",
    "LearnerSession",
    "MessageError",
    "NodeSpec",
    "RecorderNode",
    "RecorderParams",
    "configure_ros_network",
    "read_trial",
    "write_trial",
]
