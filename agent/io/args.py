"""Command-line plumbing shared by `agent` and `sim-harness`: one-line usage errors (exit 2),
output paths checked before any long work, seed lists, the package version, progress bars."""

from __future__ import annotations

import argparse
import os
import sys
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NoReturn, TypeVar

T = TypeVar("T")


class UsageError(ValueError):
    """A bad argument: the message names it and says what to give instead (exit 2)."""


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("gasleak-agent")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"


def doc_summary(doc: str | None) -> str:
    """A module docstring's first paragraph as one line (a --help description): whole
    sentences, not its first physical line."""
    para = (doc or "").strip().split("\n\n", 1)[0]
    return " ".join(para.split())


class DefaultsFormatter(argparse.HelpFormatter):
    """Each option's help followed by "(default: X)", unless the help already says its
    default or there is none to show (None, False, a flag)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        h = action.help or ""
        d = action.default
        if (not action.option_strings or d is None or d is False or d is argparse.SUPPRESS
                or "default" in h or isinstance(action, argparse._HelpAction)):
            return h
        return f"{h} (default: %(default)s)" if h else "(default: %(default)s)"


class ArgParser(argparse.ArgumentParser):
    """argparse with a one-line error ('PROG: error: ...; see PROG --help'), exit 2, and
    every option's default shown in --help (`DefaultsFormatter`)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}; see `{self.prog} --help`\n")

    def out_dir(self, path: str | os.PathLike, flag: str = "--out") -> Path:
        """`check_out_dir`, a failure reported as this parser's one-line error (exit 2)."""
        try:
            return check_out_dir(path, flag)
        except UsageError as exc:
            self.exit(2, f"{self.prog}: error: {exc}\n")



def _probe_writable(d: Path) -> str | None:
    """None if a file can be created in directory d, else why not."""
    probe = d / f".write-test-{uuid.uuid4().hex}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def check_out_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Create the output directory now (before the computation) and check that files can be
    written into it; UsageError naming `flag` otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {p}: exists and is not a directory; give a directory path")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {p}: cannot create the directory ({exc.strerror or exc}); "
                         "give a writable directory path") from None
    why = _probe_writable(p)
    if why:
        raise UsageError(f"{flag} {p}: cannot write into the directory ({why}); give a "
                         "writable directory path")
    return p


def check_out_file(path: str | os.PathLike, flag: str, suffixes: tuple[str, ...]) -> Path:
    """Check an output file's suffix and that its directory exists and is writable (before
    the computation); UsageError naming `flag` otherwise."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{flag} {p}: unsupported file type {p.suffix or '(none)'!r}; give a "
                         f"name ending in {' or '.join(suffixes)}")
    if p.is_dir():
        raise UsageError(f"{flag} {p}: is a directory; give a file name")
    d = p.parent
    if not d.is_dir():
        raise UsageError(f"{flag} {p}: directory {d} does not exist; create it or give "
                         "another path")
    why = _probe_writable(d)
    if why:
        raise UsageError(f"{flag} {p}: cannot write into {d} ({why}); give a writable path")
    return p


def check_in_file(path: str | os.PathLike, flag: str, what: str) -> Path:
    """An input file that must exist and be a file; UsageError naming `flag` otherwise."""
    p = Path(path)
    if not p.exists():
        raise UsageError(f"{flag} {p}: file not found; give the path of {what}")
    if not p.is_file():
        raise UsageError(f"{flag} {p}: not a file; give the path of {what}")
    return p


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-9' (inclusive range) or '0,3,5' -> seeds; argparse type (ArgumentTypeError)."""
    try:
        a, sep, b = text.partition("-")
        if sep and a.strip():
            lo, hi = int(a), int(b)
            if hi < lo:
                raise ValueError
            return tuple(range(lo, hi + 1))
        seeds = tuple(int(x) for x in text.split(","))
        if any(s < 0 for s in seeds):
            raise ValueError
        return seeds
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"got {text!r}; expected a range like 0-9 or a list like 0,3,5 of whole numbers "
            ">= 0") from None


def choice_list(known: Iterable[str], what: str):
    """argparse type: a comma-separated subset of `known`."""
    known = tuple(known)

    def parse(text: str) -> tuple[str, ...]:
        items = tuple(x.strip() for x in text.split(",") if x.strip())
        bad = [x for x in items if x not in known]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {', '.join(bad) or '(none given)'}; choose from "
                f"{', '.join(known)} (comma-separated)")
        return items

    return parse


def progress(items: Iterable[T], total: int | None = None, desc: str = "",
             unit: str = "it") -> Iterator[T]:
    """A tqdm progress bar on stderr over `items`, shown only when stderr is a terminal
    (quiet in logs, CI and tests)."""
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit=unit, file=sys.stderr,
                    disable=not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()),
                    leave=False, dynamic_ncols=True)


def progress_bar(total: int, desc: str = "", unit: str = "step"):
    """A tqdm bar to `.update()` by hand (stages of a job), on stderr and only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                disable=not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()),
                dynamic_ncols=True)


RESULT_FILES = ("result.json", "posterior.npz", "map.png")


def refuse_run_results(out: Path, force: bool) -> None:
    """A flight's run directory (it holds flight.jsonl) keeps its own results: its
    result.json has what only the flight knew (iterations, end reason, waypoints, the wind
    calibration). UsageError unless `force`."""
    there = [f for f in RESULT_FILES if (out / f).exists()]
    if force or not there or not (out / "flight.jsonl").exists():
        return
    raise UsageError(f"--out {out}: a flight's run directory, whose {', '.join(there)} "
                     f"would be overwritten (the flight's iterations, end reason, waypoints "
                     f"and wind calibration lost); give another --out (e.g. {out / 'localize'})"
                     f" or add --force to overwrite them")
