"""The protocol layer's error type."""

from __future__ import annotations


class MessageError(ValueError):
    """A message does not have the layout, label or stamp the protocol expects."""


__all__ = ["MessageError"]
