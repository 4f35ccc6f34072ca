"""Render the CLI reference, ``docs/cli.md``, from the argparse definitions.

Run ``python -m tomorecon.cli.reference > docs/cli.md`` after changing the CLI;
``tests/cli/test_reference.py`` fails while the two differ.
"""

from __future__ import annotations

import argparse
import sys

from tomorecon.cli.main import build_parser


def render_reference(width: int = 88) -> str:
    """The CLI reference (``docs/cli.md``), generated from the argparse definitions."""
    parser = build_parser(width=width)
    parts = [
        "# CLI reference",
        "",
        "Generated from the argparse definitions by "
        "`python -m tomorecon.cli.reference > docs/cli.md`; a test checks that this "
        "file matches them. Exit status: 0 done; 2 bad input, in one line on stderr; 3 a "
        "run that completed but failed (a sweep with failed instances, a PIV run whose "
        "reconstruction did not succeed), saying how to retry; 1 an internal error (a bug), "
        "with its traceback; 130 interrupted.",
        "",
        "Progress: on a terminal, long steps (a phase sweep, the demo's steps, Monte-Carlo "
        "trials, a comparison's instances) are drawn live on stderr, one row each with a bar "
        "(a spinner when the amount is unknown), done/total, the time elapsed and the "
        "estimated time left; the rows vanish as steps end, and an outermost step that took "
        "a second or more leaves one line with its count and duration. Off a terminal (a "
        "log, a pipe) and with --json nothing is drawn, so stdout and stderr hold only "
        "results and messages.",
        "",
        "## tomorecon",
        "",
        "```",
        parser.format_help().rstrip(),
        "```",
    ]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, subparser in sub.choices.items():
        parts += ["", f"## tomorecon {name}", "", "```", subparser.format_help().rstrip(), "```"]
    return "\n".join(parts) + "\n"


if __name__ == "__main__":  # pragma: no cover
    sys.stdout.write(render_reference())
