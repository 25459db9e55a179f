"""MkDocs hooks for the reference site (``hooks:`` in mkdocs.yml).

- ``<!-- cli-help: COMMAND -->`` becomes the ``--help`` text of ``jaxlagrange COMMAND`` (``<!-- cli-help -->`` that
  of ``jaxlagrange`` itself), taken from the parser at build time, so the page cannot drift from the code.
- ``<!-- include: PATH -->`` becomes the Markdown file ``PATH`` (relative to the repository root), its headings one
  level down and its relative links reduced to their text (their targets are not pages of the site). The
  benchmark tables are written by benchmark scripts into ``benchmarks/``; the site shows them as they are.
- ``::: NAME`` directives for a name in ``PENDING`` are dropped, with a note, while that name does not import: they
  document modules and functions that land in this round from other branches, and appear once they do.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Names documented ahead of their landing (this round's contract). Remove an entry once its name is on main.
PENDING: tuple[str, ...] = ()

_CLI = re.compile(r"^<!-- cli-help(?:: (?P<command>[\w-]+))? -->$", re.M)
_INCLUDE = re.compile(r"^<!-- include: (?P<path>\S+) -->$", re.M)
_DIRECTIVE = re.compile(r"^::: (?P<name>[\w.]+)\n(?P<options>(?:[ \t]+.*\n?)*)", re.M)
_LINK = re.compile(r"(?<!!)\[(?P<text>[^\]]+)\]\((?!https?:|#|mailto:)[^)]+\)")


def cli_parsers() -> dict[str, argparse.ArgumentParser]:
    """``{command: parser}`` of the ``jaxlagrange`` command line; ``""`` is the top-level parser."""
    from jaxlagrange.cli import build_parser

    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"": parser, **sub.choices}


def _help(command: str) -> str:
    parser = cli_parsers()[command]
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal's width: fix it, so builds agree
    try:
        text = parser.format_help()
    finally:
        if saved is None:
            os.environ.pop("COLUMNS")
        else:
            os.environ["COLUMNS"] = saved
    return f"```text\n{text.rstrip()}\n```"


def _include(path: str) -> str:
    text = (ROOT / path).read_text(encoding="utf-8")
    text = re.sub(r"^(#+) ", r"#\1 ", text, flags=re.M)
    return _LINK.sub(lambda m: m["text"], text)


def _importable(name: str) -> bool:
    """Whether ``name`` (a module, or an attribute of one) exists."""
    module, _, attr = name.rpartition(".")
    with contextlib.suppress(ImportError):
        importlib.import_module(name)
        return True
    try:
        return hasattr(importlib.import_module(module), attr)
    except ImportError:
        return False


def _drop_pending(markdown: str) -> str:
    """Drop the directives of pending names that do not import, with one note per pending prefix."""
    noted = set()

    def directive(match: re.Match) -> str:
        name = match["name"]
        prefix = next((p for p in PENDING if name.startswith(p)), None)
        if prefix is None or _importable(name):
            return match[0]
        if prefix in noted:
            return ""
        noted.add(prefix)
        note = f"`{prefix}` is not in this version yet: its reference appears here then."
        return f'!!! note "Not in this version"\n    {note}\n\n'

    return _DIRECTIVE.sub(directive, markdown)


def on_page_markdown(markdown: str, page, config, files) -> str:
    markdown = _CLI.sub(lambda m: _help(m["command"] or ""), markdown)
    markdown = _INCLUDE.sub(lambda m: _include(m["path"]), markdown)
    return _drop_pending(markdown)
