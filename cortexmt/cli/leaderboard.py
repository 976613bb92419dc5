"""``cortexmt-leaderboard validate|render|compare``: check submissions, regenerate the tables,
compare two runs on the same seeds. Works from any folder: without ``--root`` the leaderboard
folder is the one next to the installed package (``cortexmt/../leaderboard``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cortexmt.leaderboard import (
    LeaderboardNotFound,
    SubmissionError,
    check_all_submissions,
    check_submission,
    compare,
    find_root,
    read_json,
)
from cortexmt.leaderboard_readme import render


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cortexmt-leaderboard", description=__doc__)
    parser.add_argument("command", choices=["validate", "render", "compare"])
    parser.add_argument(
        "runs",
        nargs="*",
        type=Path,
        help="with compare: two results files A and B (any cortexmt-eval output)",
    )
    parser.add_argument(
        "--root",
        type=Path,
        default=None,
        help="the leaderboard folder (default: the checkout's, next to the cortexmt package); "
        "compare reads only its schema.json",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="with render: fail if README.md is not what render would write",
    )
    args = parser.parse_args(argv)
    if (args.command == "compare") != bool(args.runs):
        parser.error("compare takes two results files; validate and render take none")
    if args.command == "compare" and len(args.runs) != 2:
        parser.error(f"compare takes two results files, got {len(args.runs)}")
    try:
        root = find_root(args.root)
        if args.command == "compare":
            schema = read_json(root / "schema.json")
            a, b = (check_submission(path, schema, in_board=False) for path in args.runs)
            print(compare(a, b))
            return 0
        if args.command == "validate":
            entries = check_all_submissions(root)
            print(f"{len(entries)} submissions valid in {root}")
            return 0
        if render(root, check=args.check):
            print(f"{root / 'README.md'} is up to date" if args.check else f"rendered {root}")
            return 0
        print(
            f"{root / 'README.md'} is stale: run `cortexmt-leaderboard render`",
            file=sys.stderr,
        )
        return 1
    except LeaderboardNotFound as error:
        print(f"cortexmt-leaderboard: {error}", file=sys.stderr)
        return 2
    except SubmissionError as error:
        print(f"invalid submission: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
