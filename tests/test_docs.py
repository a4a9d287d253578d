"""The docs cannot fall behind the code: every CLI flag is in docs/api.md under its command,
every script is listed, every script path the docs and the README name exists, and the README
stays short and opens with its two commands. (mkdocs itself runs in `make docs`.)"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from finger_rl.cli.app import build_parser

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api.md"


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


def _section(text: str, command: str) -> str:
    heading = f"### `finger-rl {command}`"
    assert heading in text, f"docs/api.md has no section {heading}"
    rest = text.split(heading, 1)[1]
    return re.split(r"\n#{2,3} ", rest, maxsplit=1)[0]


def test_every_cli_flag_is_in_the_api_page():
    text = API.read_text()
    parser, commands = _subcommands()
    missing = [
        o
        for a in parser._actions
        for o in a.option_strings
        if o not in ("-h", "--help") and f"`{o}`" not in text
    ]
    for name, sub in commands.items():
        section = _section(text, name)
        missing += [
            f"{name} {o}"
            for a in sub._actions
            for o in a.option_strings
            if o not in ("-h", "--help") and f"`{o}`" not in section
        ]
    assert not missing, f"flags missing from docs/api.md: {missing}"


def test_every_robustness_flag_is_on_its_line_of_the_api_page():
    from finger_rl.cli import robustness

    line = next(ln for ln in API.read_text().splitlines() if "python -m finger_rl.cli.robustness" in ln)
    flags = [o for a in robustness.parser()._actions for o in a.option_strings if o not in ("-h", "--help")]
    assert "--hw-reference" in flags
    assert not [o for o in flags if o not in line], f"robustness flags missing from docs/api.md: {flags}"


def test_every_script_is_listed_and_every_named_script_exists():
    listing = (ROOT / "docs" / "benchmarks.md").read_text() + (ROOT / "scripts" / "README.md").read_text()
    scripts = sorted(
        p.relative_to(ROOT).as_posix() for p in (ROOT / "scripts").rglob("*.py") if p.name != "record.py"
    )
    assert not [s for s in scripts if s not in listing]
    named = set()
    for doc in [ROOT / "README.md", ROOT / "scripts" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        named |= set(re.findall(r"scripts/[\w/]+\.py", doc.read_text()))
    assert not [n for n in sorted(named) if not (ROOT / n).is_file()]


def test_readme_is_short_and_opens_with_the_two_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200
    commands = [line.split("#")[0].strip() for line in lines if line.startswith("make ")]
    assert commands[:2] == ["make run", "make test"]
    first_block = next(i for i, line in enumerate(lines) if line.startswith("```"))
    assert (
        first_block < 12
        and lines[first_block + 1].startswith("make run")
        and lines[first_block + 2].startswith("make test")
    )
