"""The ``gpp`` command line: one entry point, one subcommand per job.

Errors in what the user typed (an unknown problem, a parameter out of its Table 4.4
range, an inconsistent combination) are printed as one line naming the parameter and
what is allowed, with exit code 2 and no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from actors import cli as actor_cli
from cli import experiment, problems, runs, train
from fleet import cli as fleet_cli
from gpp import VERSION
from gpp.params import ParamError
from learner_service import cli as learner_cli
from operator_console import cli as console_cli
from operator_console import cli_record, cli_run

# In the order `gpp --help` lists them.
SUBCOMMANDS = (
    problems,
    train,
    experiment,
    actor_cli,
    learner_cli,
    fleet_cli,
    console_cli,
    cli_record,
    cli_run,
    runs,
)


class _Help(argparse.HelpFormatter):
    """Every option with a concrete default shows it, so --help never leaves one out."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        shown = "default" in text.lower() or f"({action.default})" in text
        if action.option_strings and not shown and action.default not in (None, False, True):
            if action.default is not argparse.SUPPRESS:
                text += " (default %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # one line, exit 2, as for parameter errors
        self.exit(2, f"gpp: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gpp", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"gpp {VERSION}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse as in the usage line, in any order: a ``name=value`` that argparse could not
    place because an option came between it and the problem is a problem parameter."""
    args, extra = parser.parse_known_args(argv)
    stray = [x for x in extra if x.startswith("-") or "=" not in x]
    if stray or (extra and not hasattr(args, "overrides")):
        parser.error(f"unrecognized arguments: {' '.join(stray or extra)}")
    if extra:
        args.overrides = [*(args.overrides or []), *extra]
    return args


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parse(parser, argv)
    try:
        return int(args.func(args) or 0)
    except ParamError as exc:
        print(f"gpp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `gpp ... | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
