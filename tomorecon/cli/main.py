"""The ``tomorecon`` command.

The CLI parses, calls the public API, writes outputs and returns an exit code.
Bad input (bad arguments, bad values, unreadable files) becomes one line on
stderr and exit status 2; any other exception is a bug and exits with status 1
and its traceback; an interrupt becomes one line and status 130.
"""

from __future__ import annotations

import argparse
import functools
import sys
import traceback
from collections.abc import Sequence

from tomorecon import __version__
from tomorecon.cli._common import (
    Parser,
    UsageError,
)
from tomorecon.cli.calibrate_cmd import add_calibrate_command
from tomorecon.cli.demo_cmd import add_demo_command
from tomorecon.cli.geometry_cmd import add_geometry_command
from tomorecon.cli.phase_cmds import add_phase_commands
from tomorecon.cli.piv_cmd import add_piv_command
from tomorecon.cli.progress import cli_progress
from tomorecon.cli.psf_cmd import add_psf_command
from tomorecon.cli.reconstruct_cmd import add_reconstruct_command
from tomorecon.cli.recording_cmd import add_synth_recording_command
from tomorecon.cli.render_cmd import add_render_command
from tomorecon.cli.reproduce_cmd import add_reproduce_command
from tomorecon.cli.selfcal_cmd import add_selfcal_command
from tomorecon.cli.synth_cmd import add_synth_command
from tomorecon.cli.target_cmd import add_synth_target_command
from tomorecon.cli.theory_cmds import add_theory_commands
from tomorecon.core.errors import TomoreconError


def build_parser(width: int | None = None) -> argparse.ArgumentParser:
    """The argparse definition of the ``tomorecon`` command.

    Parameters
    ----------
    width : int, optional
        Fixed help width (the CLI reference in ``docs/cli.md`` is rendered at
        88 columns); by default argparse follows the terminal.
    """
    common = {}
    if width is not None:
        common["formatter_class"] = functools.partial(argparse.HelpFormatter, width=width)
    parser = Parser(
        prog="tomorecon",
        description="Sparse volume reconstruction for tomographic PIV.",
        **common,
    )
    parser.add_argument("--version", action="version", version=f"tomorecon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=Parser)
    add_geometry_command(sub, **common)
    add_theory_commands(sub, **common)
    add_reconstruct_command(sub, **common)
    add_synth_command(sub, **common)
    add_synth_target_command(sub, **common)
    add_synth_recording_command(sub, **common)
    add_calibrate_command(sub, **common)
    add_selfcal_command(sub, **common)
    add_psf_command(sub, **common)
    add_phase_commands(sub, **common)
    add_demo_command(sub, **common)
    add_render_command(sub, **common)
    add_piv_command(sub, **common)
    add_reproduce_command(sub, **common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI and return its exit status.

    0: done. 2: bad input (a :class:`~tomorecon.core.errors.TomoreconError`, a
    command line that does not parse, or an operating-system error on a path the
    user gave), reported in one line. 3: a run that completed but failed (a
    phase sweep with failed instances, a PIV run whose reconstruction did not
    succeed), returned by the command itself with a line saying how to retry.
    1: anything else, which is a bug in tomorecon: a line saying so, then the
    traceback. 130: interrupted.

    The progress of long steps is drawn on stderr only when it is a terminal and
    the command has no ``--json`` (:func:`tomorecon.cli.progress.cli_progress`).
    """
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        with cli_progress(args):  # a live display on a terminal, nothing in a log or --json
            return int(args.func(args))
    except (UsageError, TomoreconError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, TomoreconError) and args is not None:
            message = _name_the_option(parser, args.command, message)
        print(f"tomorecon: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tomorecon: interrupted", file=sys.stderr)
        return 130
    except Exception:  # anything else is a bug: say so, with the traceback to report
        print("tomorecon: internal error (a bug in tomorecon; please report it with the "
              "traceback below)", file=sys.stderr)
        traceback.print_exc(file=sys.stderr)
        return 1


#: The library's name of a parameter, for each option that carries it.
_API_NAMES = {"--d": ("d",), "--cameras": ("n_cameras",), "--layers": ("n_layers",),
              "--particles": ("n_particles", "particles", "k"), "--trials": ("n_trials", "trials"),
              "--sweeps": ("n_sweeps",), "--seed": ("seed", "rng"), "--window": ("window",),
              "--overlap": ("overlap",), "--passes": ("passes",), "--low": ("low",),
              "--high": ("high",), "--exact-tol": ("exact_tol",),
              "--ghost-threshold": ("ghost_threshold",), "--workers": ("n_workers",)}


def _name_the_option(parser: argparse.ArgumentParser, command: str, message: str) -> str:
    """Prefix a library message about parameter ``n_cameras`` with the option the user typed.

    The library names its parameters (``n_cameras must be from 3 to 8``); the user
    typed ``--cameras``. Only options of the command that ran are named.
    """
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    options = {o for a in sub.choices[command]._actions for o in a.option_strings}
    for option, names in _API_NAMES.items():
        if option in options and any(message.startswith(f"{n} ") or message.startswith(f"{n}:")
                                     for n in names):
            return f"argument {option}: {message}"
    return message


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
