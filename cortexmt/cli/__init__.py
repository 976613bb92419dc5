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


def add_observation_arguments(parser: argparse.ArgumentParser) -> None:
    """``--image-size`` and ``--render-size``, the observation scale of collect, train and
    eval; read them with :func:`observation_from`."""
    from cortexmt.catalogue import DEFAULT_IMAGE_SIZE

    parser.add_argument(
        "--image-size",
        type=int,
        default=DEFAULT_IMAGE_SIZE,
        help=f"side of the frames agents see, in pixels (default {DEFAULT_IMAGE_SIZE})",
    )
    parser.add_argument(
        "--render-size",
        type=int,
        default=None,
        help="side rendered before the centre crop to --image-size (default: no crop; the "
        "paper scale is --image-size 224 --render-size 256)",
    )


def observation_from(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The :class:`~cortexmt.catalogue.ObservationConfig` the options give; a size it refuses
    is a usage error in its words."""
    from cortexmt.catalogue import ObservationConfig

    try:
        return ObservationConfig(args.image_size, args.render_size)
    except ValueError as error:
        parser.error(str(error))


def agent_options(parser: argparse.ArgumentParser, items: list[str]) -> tuple[tuple[str, str], ...]:
    """``--agent-option KEY=VALUE`` items as pairs, in the order given; a malformed one is a
    usage error naming it."""
    options = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--agent-option expects KEY=VALUE, got {item!r}")
        options.append((key, value))
    return tuple(options)
