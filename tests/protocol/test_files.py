"""protocol/files: the one rule for shipped-or-path, the one TOML reader, key lines, the writer."""

from __future__ import annotations

import datetime
import tomllib
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from protocol.files import (
    key_line,
    parse_toml,
    read_toml,
    shipped_names,
    shipped_or_path,
    toml_document,
    toml_value,
    where,
)

TEXT = """\
name = "c"          # line 1
seeds = [1, 2]

[rig]
name = "lab"        # line 5
mass_kg = 1.0

[[perturb]]
name = "a"          # line 9
"friction.sigma2_N_s_per_m" = 0.5

[[perturb]]         # a comment after the header
name = "b"          # line 13
"friction.sigma2_N_s_per_m" = [0.5, 2.0]
"""


@pytest.fixture
def shipped(tmp_path: Path) -> Path:
    directory = tmp_path / "shipped"
    directory.mkdir()
    for name in ("lab", "machine-hydraulic", "machine"):
        (directory / f"{name}.toml").write_text(f'name = "{name}"\n')
    (directory / "notes.txt").write_text("not a TOML file\n")
    return directory


def test_shipped_names_are_the_toml_stems_sorted(shipped: Path) -> None:
    assert shipped_names(shipped) == ["lab", "machine", "machine-hydraulic"]


def test_a_bare_name_is_shipped_a_path_is_a_path(shipped: Path, tmp_path: Path) -> None:
    assert (
        shipped_or_path("machine-hydraulic", shipped, "rig") == shipped / "machine-hydraulic.toml"
    )
    own = tmp_path / "own.toml"
    own.write_text("x = 1\n")
    assert shipped_or_path(str(own), shipped, "rig") == own
    with pytest.raises(
        ConfigError,
        match=r"^rig: 'nope' is neither a shipped rig \(lab, machine, machine-hydraulic\) nor a "
        "TOML file$",
    ):
        shipped_or_path("nope", shipped, "rig")
    with pytest.raises(ConfigError, match=r"^--rig 'nope' is neither a shipped rig"):
        shipped_or_path("nope", shipped, "rig", "--rig")


def test_a_relative_path_is_looked_up_beside_the_file_that_names_it(
    shipped: Path, tmp_path: Path
) -> None:
    base = tmp_path / "campaign"
    (base / "rigs").mkdir(parents=True)
    (base / "rigs" / "heavy.toml").write_text("x = 1\n")
    found = shipped_or_path("rigs/heavy.toml", shipped, "rig", base=base)
    assert found == (base / "rigs" / "heavy.toml").resolve()
    assert shipped_or_path("lab", shipped, "rig", base=base) == shipped / "lab.toml"
    with pytest.raises(ConfigError, match=r"'rigs/light\.toml' is neither a shipped rig"):
        shipped_or_path("rigs/light.toml", shipped, "rig", base=base)


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"x = \n", r"^rig .*bad\.toml: not valid TOML: "),
        (b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n", r"^rig .*bad\.toml: not valid TOML: nested"),
        (
            b'x = "Ger\xe4t"\n',
            r"^rig: cannot read .*bad\.toml: not UTF-8 text \(byte 8: b'\\xe4'\)",
        ),
    ],
)
def test_a_bad_file_is_one_line(tmp_path: Path, content: bytes, says: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=says) as err:
        read_toml(path, "rig")
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match=r"^rig: cannot read .*missing\.toml: No such file"):
        read_toml(tmp_path / "missing.toml", "rig")


@pytest.mark.parametrize(
    ("key", "table", "index", "line"),
    [
        ("name", None, None, 1),  # anywhere: the first
        ("name", "", None, 1),  # the top level
        ("mass_kg", "", None, None),  # not at the top level
        ("mass_kg", "rig", None, 6),
        ("rig.mass_kg", None, None, 6),  # by its last part
        ("name", "rig", None, 5),
        ("name", "perturb", 1, 13),  # the second [[perturb]]
        ("friction.sigma2_N_s_per_m", "perturb", 0, 10),  # a quoted dotted key
        ("friction.sigma2_N_s_per_m", "perturb", 1, 14),
        ("name", "perturb", 2, None),  # there is no third
        ("rig", None, None, 4),  # no line assigns it: the table of that name
        ("nope", None, None, None),
    ],
)
def test_key_line(key: str, table: str | None, index: int | None, line: int | None) -> None:
    assert key_line(TEXT, key, table, index) == line
    assert where(TEXT, "c.toml", key, table, index) == (
        "c.toml" if line is None else f"c.toml:{line}"
    )


def test_the_writer_round_trips_every_toml_value() -> None:
    doc = {
        "name": 'a "quoted"\ttab and DEL \x7f',
        "n": -(2**63),
        "x": 0.1,
        "big": 1e300,
        "inf": float("inf"),
        "flag": False,
        "when": datetime.date(2026, 12, 16),
        "at": datetime.time(9, 30, 0, 500),
        "stamp": datetime.datetime(2026, 12, 16, 9, 30, tzinfo=datetime.UTC),
        "list": [1, "two", [3.0]],
        "inline": {"a b": 1},
        "odd key.with dot": 1,
        "empty": {},
        "t": {"k": 1, "sub": {"deep": [1]}, "rows": [{"a": 1, "nested": {"b": 2}}, {"a": 2}]},
        "rows": [{"a": 1}],
    }
    text = toml_document(doc, "written by a test\nsecond line")
    assert text.startswith("# written by a test\n# second line\n\n")
    assert tomllib.loads(text) == doc
    assert "[t.sub]" in text and "[[t.rows]]" in text and "nested = {b = 2}" in text
    assert parse_toml(toml_value(doc["name"]).join(["s = ", "\n"]), "s")["s"] == doc["name"]


def test_the_writer_refuses_what_toml_cannot_hold() -> None:
    with pytest.raises(ConfigError, match=r"^None cannot be written as TOML$"):
        toml_value(None)
    with pytest.raises(ConfigError, match=r"^<object object at 0x\w+> cannot be written as TOML$"):
        toml_document({"t": {"x": object()}})
