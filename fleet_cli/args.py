"""Argument parsing for every fleet command: one readable line and exit status 2 on bad input."""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error (argparse prints the usage too) and status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def prog_name(script: str, entry_point: str) -> str:
    """The name a command reports itself by: how it was started (``run_fleet.py`` as a script,
    ``fleet-run`` as an entry point), else ``script`` (called as a function, from a test)."""
    started = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return started if started in (script, entry_point) else script


def fail(prog: str, text: str, code: int = 2) -> int:
    """Print ``prog: error: text`` on one line (whitespace folded) and return ``code``."""
    print(f"{prog}: error: {' '.join(str(text).split())}", file=sys.stderr)
    return code


def writable_dir(path: str | os.PathLike, flag: str) -> Path:
    """``path`` resolved and created with its parents, checked writable before any work whose
    results go there; ValueError naming ``flag`` otherwise (a mission that flew for minutes then
    failed to write its files, with a traceback, was what happened before)."""
    out = Path(path).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write there ({exc.strerror or exc})") from None
    return out


def writable_file(path: str | os.PathLike, flag: str) -> Path:
    """``path`` resolved, checked writable (its directory must exist) without leaving a file
    behind; ValueError naming ``flag`` otherwise."""
    out = Path(path).resolve()
    existed = out.exists()
    try:
        if out.is_dir():
            raise IsADirectoryError(21, "it is a directory")
        with open(out, "ab"):
            pass
        if not existed:
            out.unlink()
    except OSError as exc:
        raise ValueError(f"{flag} {path}: cannot write it ({exc.strerror or exc})") from None
    return out


def _number(kind, text: str, ok, what: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: must be {what}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f"invalid value {text!r}: must be {what}")
    return v


def positive_int(text: str) -> int:
    return _number(int, text, lambda v: v > 0, "a positive integer")


def non_negative_int(text: str) -> int:
    return _number(int, text, lambda v: v >= 0, "a non-negative integer")


def positive_seconds(text: str) -> float:
    return _number(float, text, lambda v: v > 0 and v != float("inf"), "a positive number of seconds")


def split_list(text: str, what: str) -> list[str]:
    """``a,b,c`` -> ['a', 'b', 'c']; ValueError on an empty item."""
    items = [x.strip() for x in text.split(",")]
    if not all(items):
        raise ValueError(f"{what} {text!r}: expected names separated by commas")
    return items


def parse_ids(text: str) -> list[int]:
    """``3``, ``0-7`` or ``0,2,5-6`` -> sorted vehicle ids; ValueError otherwise."""
    ids: set[int] = set()
    for token in (t.strip() for t in text.split(",")):
        lo, _, hi = token.partition("-")
        try:
            span = range(int(lo), int(hi or lo) + 1)
        except ValueError:
            raise ValueError(f"--ids {text!r}: expected I, I-J or a comma-separated list of them") from None
        if not span or span.start < 0:
            raise ValueError(f"--ids {text!r}: expected ids 0 and up, I <= J")
        ids.update(span)
    return sorted(ids)
