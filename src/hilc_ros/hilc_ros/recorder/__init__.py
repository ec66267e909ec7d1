"""The ``recorder`` node: one rosbag2 bag per trial, announced when it holds every sample."""

from .config import RecorderParams
from .node import SPEC, RecorderNode, main

__all__ = ["SPEC", "RecorderNode", "RecorderParams", "main"]
