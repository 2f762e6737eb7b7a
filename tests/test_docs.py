"""The documentation: the CLI reference covers every command, the examples are included, the README's links resolve."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))

import gen_cli  # noqa: E402  (the MkDocs hook lives beside the pages)


def _leaf_commands(parser: argparse.ArgumentParser, prog: str) -> list[str]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [prog]
    return [c for name, child in subs[0].choices.items() for c in _leaf_commands(child, f"{prog} {name}")]


def test_cli_reference_has_every_command_and_option():
    from fusionservo.cli import build_parser

    text = gen_cli.reference()
    parser = build_parser()
    commands = _leaf_commands(parser, "fusionservo")
    assert {"fusionservo demo", "fusionservo doctor", "fusionservo train", "fusionservo se3 train"} <= set(commands)
    for prog in commands:
        assert f"## `{prog}`" in text, prog
    sv = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["servo"]
    for action in sv._actions:
        for flag in action.option_strings:
            if flag not in ("-h", "--help"):
                assert f"`{flag}`" in text, flag


def test_every_example_is_included_by_a_page():
    pages = "".join(p.read_text() for p in (ROOT / "docs").rglob("*.md"))
    for example in (ROOT / "examples").glob("*.py"):
        assert f'--8<-- "examples/{example.name}"' in pages, example.name


def test_readme_keeps_the_two_commands_and_its_links_resolve():
    readme = (ROOT / "README.md").read_text()
    assert "```bash\nbash scripts/run.sh demo\n```" in readme and "```bash\nbash scripts/run.sh test\n```" in readme
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", readme)
    assert len(links) > 15
    for link in links:
        assert (ROOT / link).exists(), link
    assert (ROOT / "docs" / "images" / "episode.gif").stat().st_size < 500_000
