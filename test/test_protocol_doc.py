"""docs/PROTOCOL.md documents every name of the protocol's table, with its type."""

from __future__ import annotations

from pathlib import Path

import pytest
from hilc_ros.protocol import SERVICES, TOPICS

DOC = (Path(__file__).resolve().parents[1] / "docs" / "PROTOCOL.md").read_text()


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_every_topic_is_documented_with_its_type(name: str) -> None:
    row = next((line for line in DOC.splitlines() if line.startswith(f"| `{name}` |")), None)
    assert row is not None, f"{name} is not in docs/PROTOCOL.md's topic table"
    assert TOPICS[name].msgtype.replace("/msg/", "/") in row
    assert TOPICS[name].publisher in row


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_service_is_documented(name: str) -> None:
    row = next((line for line in DOC.splitlines() if line.startswith(f"| `{name}` |")), None)
    assert row is not None, f"{name} is not in docs/PROTOCOL.md's service table"
    assert SERVICES[name].server in row
