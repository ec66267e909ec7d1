"""The bag layer's error type."""

from __future__ import annotations


class BagError(ValueError):
    """A bag cannot be written or read as a trial; the message says which bag and why."""


__all__ = ["BagError"]
