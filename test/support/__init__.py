"""The test suite's support code, reached by tests only through the ``support`` fixture of
the root ``conftest.py`` (never imported by a test module)."""

from . import bags, configs, graph, netns, ros, sim, sniff

__all__ = ["bags", "configs", "graph", "netns", "ros", "sim", "sniff"]
