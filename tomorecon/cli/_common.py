"""Pieces shared by the CLI commands."""

from __future__ import annotations

import argparse
import json
import math

from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import MAX_LIST_VALUES, check_count, parse_memory
from tomorecon.geometry import GEOMETRY_NAMES


class UsageError(Exception):
    """A command line that cannot be carried out; printed as one line."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that reports errors as exceptions, not usage dumps."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def format_table(rows: list[tuple[str, str]]) -> str:
    """Two aligned columns: key, then value."""
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def format_grid(header: list[str], rows: list[list[str]]) -> str:
    """A right-aligned table with a header row."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def add_geometry_arguments(p: argparse.ArgumentParser, *, d_help: str,
                           d_metavar: str = "D", layers: bool = True,
                           optional: bool = False) -> None:
    """NAME, --d, --cameras, --layers: how every command names a lattice geometry.

    ``optional``: NAME and --d may be left out (a command with another form,
    such as ``advise --case``, checks them itself).
    """
    p.add_argument("name", choices=GEOMETRY_NAMES, metavar="NAME",
                   nargs="?" if optional else None, default=None,
                   help="one of: " + ", ".join(GEOMETRY_NAMES))
    p.add_argument("--d", required=not optional, default=None, metavar=d_metavar, help=d_help)
    p.add_argument("--cameras", type=int, default=None, metavar="N",
                   help="camera count for 'square', 3 to 8 (default 4)")
    if layers:
        p.add_argument("--layers", type=int, default=None, metavar="L",
                       help="layer count for 'hexagon3-layers' (default d)")


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer >= ``minimum``, for ``what``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return value

    parse.__name__ = parse.__doc__ = f"an integer >= {minimum} ({what})"
    return parse


#: argparse types: seeds (>= 0) and counts (>= 1: trials, sweeps, passes, workers, windows).
nonneg_int = _int_at_least(0, "seeds")
pos_int = _int_at_least(1, "counts")


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1) (window overlap)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}")
    return value


def parse_list(option: str, text: str, kind: type = int) -> list:
    """``A,B,C`` as a list of ``kind``; empty entries (``10,,20``) are refused."""
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise UsageError(f"argument {option}: give comma-separated values without empty "
                         f"entries, got {text!r}")
    try:
        return [kind(p) for p in parts]
    except ValueError:
        name = "int" if kind is int else "number"
        raise UsageError(f"argument {option}: invalid {name} in {text!r}") from None


def parse_int(option: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise UsageError(f"argument {option}: invalid int value: {text!r}") from None


def parse_d_list(text: str, option: str = "--d") -> list[int]:
    """``30``, ``10,20,30`` or ``START:STOP:STEP`` (STOP included) as a list of ints.

    ``option`` is the option's name as the user typed it, for the messages.
    """
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise UsageError(f"argument {option}: a range is START:STOP:STEP, got {text!r}")
        start, stop, step = (parse_int(option, p) for p in parts)
        if step <= 0 or stop < start:
            raise UsageError(f"argument {option}: need STEP > 0 and STOP >= START, "
                             f"got {text!r}")
        check_count(f"argument {option}", (stop - start) // step + 1, MAX_LIST_VALUES, "values")
        return list(range(start, stop + 1, step))
    if not text:
        raise UsageError(f"argument {option}: give a number, a comma-separated list or "
                         f"START:STOP:STEP")
    check_count(f"argument {option}", text.count(",") + 1, MAX_LIST_VALUES, "values")
    return parse_list(option, text)


def add_memory_argument(p: argparse.ArgumentParser) -> None:
    """``--max-memory SIZE``: the limit every memory estimate of the command is held to."""
    p.add_argument("--max-memory", default=None, metavar="SIZE",
                   help="refuse work whose estimated memory exceeds SIZE: 8G, 512M, 24GiB "
                        "(powers of 1024), 8GB (powers of 1000) or bytes (default: the "
                        "memory this machine has)")


def memory_limit(args: argparse.Namespace) -> int | None:
    """The ``--max-memory`` limit in bytes, or None for the machine's memory."""
    text = getattr(args, "max_memory", None)
    return None if text is None else parse_memory(text, "--max-memory")


def _finite_or_none(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def dump_json(value: object) -> str:
    """JSON for ``--json``: NaN and infinities become null, which every JSON reader takes."""
    return json.dumps(_finite_or_none(value), allow_nan=False)


def load_rig_option(path: str, option: str = "--rig"):
    """The rig file a command line names, with its errors blaming ``option``."""
    from tomorecon.io.rig_files import load_rig

    try:
        return load_rig(path)
    except TomoreconError as exc:
        text = str(exc)
        if text.startswith("path: "):
            text = text[len("path: "):]
        raise UsageError(f"argument {option}: {text}") from None
