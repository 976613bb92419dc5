"""``cortexmt-leaderboard validate|render|compare|verify``: check submissions, regenerate the
tables, compare two runs on the same seeds, play a run's episodes again to check its numbers.
Works from any folder: without ``--root`` the leaderboard folder is the one next to the
installed package (``cortexmt/../leaderboard``)."""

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
from cortexmt.verify import VerifyError, verify

#: How many results files each command takes.
RUNS = {"validate": 0, "render": 0, "compare": 2, "verify": 1}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cortexmt-leaderboard", description=__doc__)
    parser.add_argument("command", choices=list(RUNS))
    parser.add_argument(
        "runs",
        nargs="*",
        type=Path,
        help="with compare: two results files A and B (any cortexmt-eval output); with verify: one",
    )
    parser.add_argument(
        "--root",
        type=Path,
        default=None,
        help="the leaderboard folder (default: the checkout's, next to the cortexmt package); "
        "compare and verify read only its schema.json",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="with render: fail if README.md is not what render would write",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=3,
        metavar="K",
        help="with verify: episodes per task to play again, chosen at random (default 3); "
        "each is played in its whole recorded batch, whose other episodes are checked too",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="with verify: the seed that chooses the episodes (default: a random one, printed)",
    )
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="with verify: the recorded weights at another path (held to the recorded hash)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="with verify: processes replaying batches at once (default 1), each at the "
        "run's recorded threads, so the episodes are the same however many",
    )
    parser.add_argument(
        "--statistical",
        action="store_true",
        help="with verify: compare the replayed scores with the recorded ones seed by seed as "
        "paired samples (their mean difference within 3 paired standard errors of 0), not bit "
        "for bit: for a run played on another CPU or torch build, which cannot replay exactly",
    )
    args = parser.parse_intermixed_args(argv)  # options before or after the runs
    if len(args.runs) != RUNS[args.command]:
        parser.error(
            f"{args.command} takes {RUNS[args.command]} results files, got {len(args.runs)}"
        )
    for option in ("episodes", "workers"):
        if getattr(args, option) < 1:
            parser.error(f"--{option} must be >= 1, got {getattr(args, option)}")
    try:
        root = find_root(args.root)
        if args.command == "verify":
            return _verify(args.runs[0], read_json(root / "schema.json"), args)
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
            f"{root / 'README.md'} (or the tables beside the paper in "
            f"{root.parent / 'README.md'}) is stale: run `cortexmt-leaderboard render`",
            file=sys.stderr,
        )
        return 1
    except LeaderboardNotFound as error:
        print(f"cortexmt-leaderboard: {error}", file=sys.stderr)
        return 2
    except SubmissionError as error:
        print(f"invalid submission: {error}", file=sys.stderr)
        return 1


def _verify(path: Path, schema: dict, args: argparse.Namespace) -> int:
    """0 when every replayed episode equals the file's (with ``--statistical``: when they are
    consistent with it), 1 on a mismatch or a refusal."""
    try:
        verification = verify(
            path,
            schema,
            args.episodes,
            args.seed,
            args.checkpoint,
            workers=args.workers,
            statistical=args.statistical,
        )
    except VerifyError as error:
        print(f"cortexmt-leaderboard verify: refused: {error}", file=sys.stderr)
        return 1
    print(verification.report())
    return 0 if verification.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
