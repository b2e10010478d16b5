"""The HIL plugin's markers do what docs/hil.md says: ``realtime`` and ``hardware`` tests are
skipped unless the session asks for them, and run when it does."""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]

SUITE = """
import pytest

@pytest.mark.realtime
def test_on_the_wall_clock():
    assert True

@pytest.mark.hardware
def test_on_the_real_rig():
    assert True

def test_always():
    assert True
"""


@pytest.mark.parametrize(
    ("options", "passed", "skipped"),
    [
        ([], {"test_always"}, {"test_on_the_wall_clock", "test_on_the_real_rig"}),
        (["--hil-realtime"], {"test_always", "test_on_the_wall_clock"}, {"test_on_the_real_rig"}),
        (
            ["--hil-mode", "realtime"],
            {"test_always", "test_on_the_wall_clock"},
            {"test_on_the_real_rig"},
        ),
        (
            ["--hil-bus", "socketcan:can0"],
            {"test_always"},
            {"test_on_the_wall_clock", "test_on_the_real_rig"},
        ),  # a real bus, but not armed
        (
            ["--hil-bus", "socketcan:can0", "--hil-arm"],
            {"test_always", "test_on_the_real_rig"},
            {"test_on_the_wall_clock"},
        ),
    ],
)
def test_markers_skip_and_run_as_documented(
    pytester: pytest.Pytester, options: list[str], passed: set[str], skipped: set[str]
) -> None:
    pytester.makepyfile(test_suite=SUITE)
    reprec = pytester.inline_run(*options)  # the plugin comes with the package (pytest11)
    done, skips, failed = reprec.listoutcomes()
    assert failed == []
    assert {r.nodeid.split("::")[-1] for r in done} == passed
    assert {r.nodeid.split("::")[-1] for r in skips} == skipped
