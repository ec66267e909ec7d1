"""The ``controller`` node: the motor-side feedback C of Fig. 1 with the learner's arrays."""

from .config import ControllerParams
from .node import SPEC, ControllerNode, decode_joint_state, main

__all__ = ["SPEC", "ControllerNode", "ControllerParams", "decode_joint_state", "main"]
