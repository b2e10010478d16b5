"""The examples run as their readers would run them: ``pytest examples/hil_suite``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a pytest session of its own, four full runs

REPO = Path(__file__).resolve().parents[1]


def test_the_example_hil_suite_passes(tmp_path: Path) -> None:
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
         f"--basetemp={tmp_path / 'base'}", "examples/hil_suite"],
        capture_output=True, text=True, cwd=REPO, env=env, timeout=900, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    summary = done.stdout.strip().splitlines()[-1]
    passed = re.search(r"(\d+) passed", summary)
    assert passed and int(passed.group(1)) >= 4, summary  # every lockstep test ran and passed
    assert "failed" not in summary and "error" not in summary, summary
