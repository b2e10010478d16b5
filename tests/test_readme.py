"""README's test command is what CI runs: `.ci/run` ends with exactly that command."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TEST_SENTENCE = "Set up and run the tests"
#: what CI runs after README's test command: the HIL suite on the zenoh bus, as README shows it
ZENOH_HIL = "CI=1 python3 -m pytest tests/hil --hil-bus zenoh"


def readme_test_command(readme: str) -> str:
    """The one command in the fenced block after README's "Set up and run the tests" sentence."""
    at = readme.find(TEST_SENTENCE)
    assert at >= 0, f"README has no {TEST_SENTENCE!r} sentence"
    block = re.search(r"```(?:bash|sh)?\n(.*?)```", readme[at:], re.S)
    assert block, "no fenced block after the test sentence"
    lines = [line for line in block.group(1).splitlines() if line.strip()]
    assert len(lines) == 1, f"the test block should hold one command, it holds {lines}"
    return lines[0].strip()


def ci_commands(script: str) -> list[str]:
    """The commands of a shell script: its lines without comments, blank lines and set-up."""
    commands = []
    for raw in script.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        commands.append(line)
    return commands


def test_ci_runs_exactly_readmes_test_command() -> None:
    """`.ci/run` runs README's test command, then only README's zenoh HIL command."""
    readme = (REPO / "README.md").read_text()
    command = readme_test_command(readme)
    commands = ci_commands((REPO / ".ci" / "run").read_text())
    assert commands, ".ci/run runs nothing"
    assert command in commands, f".ci/run does not run README's {command!r}: {commands}"
    after = commands[commands.index(command) + 1 :]
    assert after == [ZENOH_HIL], f".ci/run runs {after!r} after README's test command"
    assert re.search(rf"^{re.escape(ZENOH_HIL)}\s", readme, re.M), f"README lacks {ZENOH_HIL!r}"


def test_ci_installs_with_the_constraints_file() -> None:
    command = readme_test_command((REPO / "README.md").read_text())
    match = re.search(r"pip install -c (\S+)", command)
    assert match, f"the test command installs without constraints: {command!r}"
    assert (REPO / match.group(1)).is_file(), f"{match.group(1)} does not exist"


def test_the_readers_find_a_changed_command() -> None:
    readme = f"x\n\n{TEST_SENTENCE}:\n\n```bash\npip install -e . && pytest\n```\n"
    script = "#!/usr/bin/env bash\nset -e\n# the command:\npip install -e . && pytest -x\n"
    assert readme_test_command(readme) == "pip install -e . && pytest"
    assert ci_commands(script)[-1] != readme_test_command(readme)
