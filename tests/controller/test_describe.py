"""The configuration a law runs with, as a run's trace records it (``controller.registry``)."""

from __future__ import annotations

import json
import math

import pytest

from controller.config import load_config
from controller.registry import BUILTIN, build_loop, describe


@pytest.mark.parametrize("law", sorted(BUILTIN))
def test_every_builtin_law_is_described_by_its_resolved_parameters(law: str) -> None:
    config = load_config("lab")
    d = describe(law, config)
    json.loads(json.dumps(d, allow_nan=False))  # strict JSON: no NaN or Infinity literals
    loop = build_loop(law, config)
    assert d["law"] == law
    assert d["class"].endswith(type(loop.law).__qualname__)
    assert d["plant"]["mass_kg"] == loop.plant.mass_kg
    assert d["thrust_area_m2"] == loop.thrust_area_m2
    for name, value in d["params"].items():  # the values the law really holds
        held = getattr(loop.law.params, name)
        finite = not isinstance(held, float) or math.isfinite(held)
        assert value == (held if finite else str(held))


def test_the_paper_reading_and_the_tuned_table_are_told_apart() -> None:
    config = load_config("lab")
    paper, tuned = describe("lugre", config), describe("lugre-tuned", config)
    assert paper["class"] == tuned["class"]
    assert paper["params"] != tuned["params"]


def test_a_user_law_is_described_by_its_table_without_starting_it() -> None:
    d = describe("tests.controller.user_law_example:FeedForwardPI", load_config("lab"))
    assert d["class"] == "tests.controller.user_law_example:FeedForwardPI"
    assert isinstance(d["table"], dict)
