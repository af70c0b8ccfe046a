"""Argument parsing of the ``nmpc-vpc`` command line: one-line errors that name the command
and suggest the closest legal word, names in any case, positive numbers, help text that
never breaks a hyphenated name."""

from __future__ import annotations

import argparse
import difflib
import math
import re
import textwrap
from collections.abc import Callable, Sequence
from typing import Any

from .errors import UsageError


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``nmpc-vpc CMD: error: ...``, with the
    closest legal word for a misspelled command or choice."""

    def error(self, message: str) -> None:  # type: ignore[override]
        wrong = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if wrong:
            message += closest(wrong.group(1), re.findall(r"'([^']*)'", wrong.group(2)))
        self.exit(2, f"{self.prog}: error: {message}\n")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help whose lines break between words only, never inside a hyphenated name."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


def unrecognized(parser: argparse.ArgumentParser, command: str | None,
                 extra: Sequence[str]) -> str:
    """The one-line error for arguments no option takes, naming the command and the
    closest option of that command."""
    sub = subparsers(parser).get(command) if command else None
    target = sub or parser
    options = [o for a in target._actions for o in a.option_strings]
    first = next((a for a in extra if a.startswith("-")), extra[0])
    what = "option" if first.startswith("-") else "argument"
    hint = closest(first.split("=", 1)[0], options) if first.startswith("-") else ""
    prog = target.prog
    return (f"{prog}: error: unrecognized {what} {first!r}{hint}; '{prog} --help' lists "
            "the options")


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parsers of the commands of ``parser``, by name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def closest(word: str, choices: Sequence[str]) -> str:
    """" (did you mean X?)" for the closest of ``choices``, or ""."""
    lower = {c.lower(): c for c in choices}
    close = difflib.get_close_matches(word.lower(), list(lower), n=1, cutoff=0.6)
    return f" (did you mean {lower[close[0]]}?)" if close else ""


def check_names(kind: str, names: Sequence[str]) -> list[str]:
    """The registered spelling of each name (case does not matter); an unknown one is a
    one-line error with the closest legal name."""
    from .bench.suites import legal_names

    legal = legal_names(kind)
    by_lower = {n.lower(): n for n in legal}
    out = []
    for n in names:
        if n not in legal and n.lower() not in by_lower:
            raise UsageError(f"unknown {kind} {n!r}{closest(n, legal)}; legal: "
                             f"{', '.join(legal)}")
        out.append(n if n in legal else by_lower[n.lower()])
    return out


def positive(kind: type, zero: bool = False) -> Callable[[str], Any]:
    """An argparse type: a positive (``zero``: non-negative) int, or a finite float.
    argparse names the option: "argument --horizon: must be a positive integer, got '0'"."""
    sign = "non-negative" if zero else "positive"
    noun = "integer" if kind is int else "number"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a {sign} {noun}, got {text!r}"
                                             ) from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite {sign} number, got {text!r}")
        if not (value >= 0 if zero else value > 0):
            raise argparse.ArgumentTypeError(f"must be a {sign} {noun}, got {text!r}")
        return value

    return parse
