"""What every subcommand's parser shares: one-line errors and checked argument types."""

from __future__ import annotations

import argparse
import math
import re


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit 2, and that takes
    no abbreviated flag (``--layer`` is not ``--layer-count``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"usdlayer: error: {message} (see {self.prog} --help)\n")

    def parse_known_args(self, args=None, namespace=None):
        if args is not None:
            args = joined_ranges(list(args))
        return super().parse_known_args(args, namespace)


#: A frame range whose first frame is negative (``-5:30``, ``-2.5:-1``): argparse alone
#: reads it as a flag, since it starts with '-'.
_NEGATIVE_RANGE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?:")


def joined_ranges(argv: list[str]) -> list[str]:
    """``--frames -5:30`` as ``--frames=-5:30``, so that a range starting with '-' is the
    flag's value (the ``=`` form works as it is)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--frames" and i + 1 < len(argv) and _NEGATIVE_RANGE.match(argv[i + 1]):
            out.append(f"--frames={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def frames(text: str) -> tuple[float, float]:
    """``A:B``, both ends included."""
    try:
        a, b = text.split(":")
        return float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected A:B, for example 1:120") from None


def _finite(text: str) -> float:
    """The number ``text`` says, or NaN when it says none."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def tolerance(text: str) -> float:
    """A tolerance: a finite number >= 0."""
    v = _finite(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number >= 0, for example 1e-6")
    return v


def seconds(text: str) -> float:
    """A duration in seconds, more than 0."""
    v = _finite(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of seconds > 0, for example 10")
    return v


def count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number >= 0")
    return v


def add_verbose(p: argparse.ArgumentParser) -> None:
    p.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")


def reader(sub, name: str, help: str, description: str, *,
           formatter_class=argparse.HelpFormatter) -> argparse.ArgumentParser:
    """The parser of a subcommand that reads one bake (BAKED), with -v."""
    p = sub.add_parser(name, help=help, description=description, formatter_class=formatter_class)
    add_verbose(p)
    p.add_argument("baked", metavar="BAKED", help="a bake written by usdlayer bake")
    return p
