"""Shared test helpers, and the fixtures of the API tests against a fake twin."""

from __future__ import annotations

import copy
import os
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from hypothesis import settings

from tests.test_api_support import ApiServer, FakeTwin, api_with_fake_twin
from twin_core.model.scenario import builtin

# Property tests search at random in `make test` (a counterexample found is kept in
# .hypothesis/ and replayed first); CI (.ci/run: HYPOTHESIS_PROFILE=ci) runs the same
# fixed sequence of examples each time, so a rare counterexample found by chance fails a
# developer's run, not a submission.
# Both from Hypothesis' defaults: a profile registered without a parent inherits the one
# loaded at the time, which is Hypothesis' own "ci" (derandomized) wherever CI is set.
_DEFAULT = settings.get_profile("default")
settings.register_profile("dev", _DEFAULT, print_blob=True)
settings.register_profile("ci", _DEFAULT, derandomize=True, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def scenario_doc(name: str = "paper", **changes: Any) -> dict[str, Any]:
    """A built-in scenario as a document, with top-level fields changed."""
    doc: dict[str, Any] = copy.deepcopy(builtin(name).model_dump(by_alias=True, exclude_none=True))
    doc.update(changes)
    return doc


@pytest.fixture
def paper_doc() -> dict[str, Any]:
    return scenario_doc("paper")


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[ApiServer, FakeTwin]]:
    """The API and a fake twin, for one test module (a module may give its own)."""
    with api_with_fake_twin() as pair:
        yield pair


@pytest.fixture(scope="module")
def api(live: tuple[ApiServer, FakeTwin]) -> httpx.Client:
    """A client of the ``live`` API."""
    return live[0].client
