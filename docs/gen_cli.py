"""MkDocs hook: writes the command-line reference from ``fusionservo.cli.build_parser()`` in place
of the marker ``<!-- fusionservo-cli -->``, so the options on the page are the parser's own."""

from __future__ import annotations

import argparse

MARKER = "<!-- fusionservo-cli -->"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _commands(parser: argparse.ArgumentParser, prog: str):
    """``(prog, parser)`` of every leaf command under ``parser``, depth first, in the parser's order."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prog, parser
        return
    for name, child in subs[0].choices.items():
        yield from _commands(child, f"{prog} {name}")


def _helps(parser: argparse.ArgumentParser) -> dict:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    out = {}
    for a in subs:
        for choice in a._choices_actions:
            out[a.choices[choice.dest]] = choice.help
            out.update(_helps(a.choices[choice.dest]))
    return out


def _options(parser: argparse.ArgumentParser) -> list[str]:
    formatter = parser._get_formatter()
    rows = ["| option | value | default | what |", "|---|---|---|---|"]
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        flags = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.dest}`"
        if a.nargs == 0:
            value = ""
        elif a.choices:
            value = " \\| ".join(f"`{c}`" for c in a.choices)
        else:
            value = f"`{a.metavar or a.dest.upper()}`"
        unset = a.default is None or a.default is False or a.default == argparse.SUPPRESS
        default = "required" if a.required else ("" if unset else f"`{a.default}`")
        rows.append(f"| {flags} | {value} | {_cell(default)} | {_cell(formatter._expand_help(a) if a.help else '')} |")
    return rows


def reference() -> str:
    """The Markdown of every command: its usage line, what it does and a table of its options."""
    from fusionservo.cli import build_parser

    top = build_parser()
    helps = _helps(top)
    parts = [f"`{top.prog} --version` prints the version; every command takes `--help`.", ""]
    for prog, parser in _commands(top, top.prog):
        usage = " ".join(parser.format_usage().split())[len("usage: "):]
        parts += [f"## `{prog}`", "", _cell(helps.get(parser, parser.description or "")), "", "```text", usage, "```", "",
                  *_options(parser), ""]
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:
    """MkDocs event: expands the marker on the page that has it."""
    return markdown.replace(MARKER, reference()) if MARKER in markdown else markdown
