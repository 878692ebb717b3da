"""Shared test helpers."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from twin_core.scenario import builtin


def scenario_doc(name: str = "paper", **changes: Any) -> dict[str, Any]:
    """A built-in scenario as a document, with top-level fields changed."""
    doc: dict[str, Any] = copy.deepcopy(builtin(name).model_dump(by_alias=True, exclude_none=True))
    doc.update(changes)
    return doc


@pytest.fixture
def paper_doc() -> dict[str, Any]:
    return scenario_doc("paper")
