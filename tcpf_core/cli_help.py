"""What every tcpf command line shares: plain help text wrapped to the terminal, ``--version``.

Descriptions are often a module's docstring, written for Sphinx; :func:`plain` turns its
markup into text (````x```` → ``x``, ``:class:`~a.b.C``` → ``C``) and :class:`CliParser` uses it
for every description and help text, wrapped to the terminal's width (argparse reads
``COLUMNS``), paragraphs kept.
"""

from __future__ import annotations

import argparse
import re
import textwrap
from importlib import metadata
from typing import Any

__all__ = ["CliParser", "add_version", "plain", "version_string"]

_ROLE = re.compile(r":(?:class|func|meth|mod|attr|data|exc|obj|ref|doc|term):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """``text`` without reStructuredText markup: roles keep their last dotted name (or the
    whole target without ``~``), literals their content, ``::`` becomes ``:``."""

    def role(m: re.Match[str]) -> str:
        target = m.group(1)
        whole = m.group(0)
        if "<" in target and target.endswith(">"):  # :ref:`text <target>`
            return target.split("<", 1)[0].strip()
        short = target.rsplit(".", 1)[-1] if "`~" in whole else target
        return short.rstrip("()") + ("()" if target.endswith("()") else "")

    text = _ROLE.sub(role, text)
    text = _LITERAL.sub(r"\1", text)
    return text.replace("::\n", ":\n")


class _PlainFormatter(argparse.HelpFormatter):
    """Help without markup, descriptions wrapped paragraph by paragraph (indented blocks,
    such as command synopses, kept as written)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out = []
        for para in re.split(r"\n\s*\n", textwrap.dedent(plain(text)).strip()):
            lines = para.splitlines()
            if lines and all(line.startswith((" ", "\t")) for line in lines):
                out.append("\n".join(indent + line for line in lines))  # a literal block
            else:
                joined = " ".join(line.strip() for line in lines)
                out.append(
                    textwrap.fill(joined, width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n\n".join(out)

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(plain(text).split()), width) or [""]


class CliParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` with tcpf's plain, wrapped help (its sub-command
    parsers too)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _PlainFormatter)
        super().__init__(*args, **kwargs)

    def add_subparsers(self, **kwargs: Any) -> Any:
        kwargs.setdefault("parser_class", CliParser)
        return super().add_subparsers(**kwargs)


def version_string(prog: str) -> str:
    """``tcpf-gcs 0.2.0``: the installed distribution's version."""
    try:
        v = metadata.version("tcpf")
    except metadata.PackageNotFoundError:  # run from a source tree without installing
        v = "unknown (not installed)"
    return f"{prog} {v}"


def add_version(parser: argparse.ArgumentParser, prog: str) -> None:
    """Add ``--version`` (prints :func:`version_string` and exits 0)."""
    parser.add_argument(
        "--version", action="version", version=version_string(prog), help="print the version"
    )
