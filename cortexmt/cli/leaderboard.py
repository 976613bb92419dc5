"""``cortexmt-leaderboard validate|render``: check submissions, regenerate the tables."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cortexmt.leaderboard import SubmissionError, render, validate_all


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cortexmt-leaderboard", description=__doc__)
    parser.add_argument("command", choices=["validate", "render"])
    parser.add_argument(
        "--root",
        type=Path,
        default=Path("leaderboard"),
        help="the leaderboard folder (default: ./leaderboard)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="with render: fail if README.md is not what render would write",
    )
    args = parser.parse_args(argv)
    try:
        if args.command == "validate":
            entries = validate_all(args.root)
            print(f"{len(entries)} submissions valid")
            return 0
        if render(args.root, check=args.check):
            print("leaderboard README is up to date" if args.check else "leaderboard rendered")
            return 0
        print(
            f"{args.root / 'README.md'} is stale: run `cortexmt-leaderboard render`",
            file=sys.stderr,
        )
        return 1
    except SubmissionError as error:
        print(f"invalid submission: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
