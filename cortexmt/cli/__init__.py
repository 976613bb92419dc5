"""Command-line entry points."""

from __future__ import annotations

import argparse

TASKS_HELP = "known | unknown | a benchmark | task names or env ids (default: known)"


def add_tasks_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--tasks`` option shared by the commands; resolve it with ``CATALOGUE.resolve``."""
    parser.add_argument("--tasks", nargs="+", default=["known"], help=TASKS_HELP)


def resolve_tasks(parser: argparse.ArgumentParser, names: list[str]) -> list:
    """``--tasks`` as catalogue specs; an unknown name ends the command with the catalogue's
    message (a usage error, exit code 2)."""
    from cortexmt.catalogue import CATALOGUE

    try:
        return CATALOGUE.resolve(names)
    except KeyError as error:  # its text is args[0]: str() would print it quoted
        parser.error(error.args[0])
