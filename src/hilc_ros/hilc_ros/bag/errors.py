"""The bag layer's error type."""

from __future__ import annotations


class BagError(ValueError):
    """A bag cannot be written or read as a trial; the message says which bag and why."""


class GapsError(BagError):
    """A bag lacks more samples than the gap policy repairs (the trial is incomplete)."""


__all__ = ["BagError", "GapsError"]
