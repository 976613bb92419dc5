"""Command-line entry points."""

from __future__ import annotations

import argparse

TASKS_HELP = "known | unknown | a benchmark | task names or env ids (default: known)"


def add_tasks_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--tasks`` option shared by the commands; resolve it with ``CATALOGUE.resolve``."""
    parser.add_argument("--tasks", nargs="+", default=["known"], help=TASKS_HELP)
