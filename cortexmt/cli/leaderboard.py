"""``cortexmt-leaderboard validate|render|submit|compare|verify``: check submissions and
entries, regenerate the pages, add a results file to an entry, compare two runs on their
common seeds, play a run's episodes again to check its numbers.
Works from any folder: without ``--root`` the leaderboard folder is the one next to the
installed package (``cortexmt/../leaderboard``)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from cortexmt.agents import add_search_path
from cortexmt.leaderboard import (
    LeaderboardNotFound,
    SubmissionError,
    check_all_submissions,
    check_submission,
    compare,
    find_root,
    read_json,
)
from cortexmt.leaderboard_entries import ROLES, SETTINGS, check_entries, submit
from cortexmt.leaderboard_readme import render
from cortexmt.verification.equivalence import EPISODES_PER_TASK, MARGIN
from cortexmt.verification.records import results_name, sha256_bytes, write_record
from cortexmt.verify import EXIT_CODES, VerifyError, verify

#: How many results files each command takes.
RUNS = {"validate": 0, "render": 0, "compare": 2, "verify": 1, "submit": 1}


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
    _add_verify_arguments(parser)
    _add_submit_arguments(parser)
    args = parser.parse_intermixed_args(argv)  # options before or after the runs
    if len(args.runs) != RUNS[args.command]:
        parser.error(
            f"{args.command} takes {RUNS[args.command]} results files, got {len(args.runs)}"
        )
    for option in ("episodes", "workers"):
        if getattr(args, option) < 1:
            parser.error(f"--{option} must be >= 1, got {getattr(args, option)}")
    if not args.margin > 0:
        parser.error(f"--margin must be > 0 points, got {args.margin}")
    try:
        root = find_root(args.root)
        if args.agent_path and args.command in ("validate", "submit", "render"):
            add_search_path(args.agent_path)  # import-path agents' privileged flags checked
        if args.command == "verify":
            return _verify(args.runs[0], root, args)
        if args.command == "submit":
            return _submit(root, args)
        if args.command == "compare":
            schema = read_json(root / "schema.json")
            a, b = (check_submission(path, schema, in_board=False) for path in args.runs)
            print(compare(a, b))
            return 0
        if args.command == "validate":
            checked = check_all_submissions(root)
            entries = check_entries(root, checked)
            print(f"{len(checked)} submissions and {len(entries)} entries valid in {root}")
            return 0
        if render(root, check=args.check):
            print(f"{root / 'README.md'} is up to date" if args.check else f"rendered {root}")
            return 0
        print(
            f"{root}'s pages (README.md, ablations.md, archive.md) are stale: run "
            "`cortexmt-leaderboard render`",
            file=sys.stderr,
        )
        return 1
    except LeaderboardNotFound as error:
        print(f"cortexmt-leaderboard: {error}", file=sys.stderr)
        return 2
    except SubmissionError as error:
        print(f"invalid submission: {error}", file=sys.stderr)
        return 1


def _add_submit_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("submit RUN.json: into an entry (made if new), then render")
    group.add_argument("--entry", help="the entry's name: lower-case letters, digits and '-'")
    group.add_argument("--title", help="a new entry's title (default: its name)")
    group.add_argument("--description", help="a new entry's one-line description (required)")
    group.add_argument("--link", help="the paper or code behind the entry")
    group.add_argument("--role", choices=ROLES, help="headline (default), ablation or reference")
    group.add_argument(
        "--setting", choices=list(SETTINGS), help="for a file covering both: known or unknown"
    )
    group.add_argument(
        "--no-render",
        action="store_true",
        help="leave the pages to a later `render` (several submits in a row)",
    )


def _submit(root: Path, args: argparse.Namespace) -> int:
    if not args.entry:
        print("cortexmt-leaderboard submit: --entry NAME is required", file=sys.stderr)
        return 2
    entry, target = submit(
        root,
        read_json(root / "schema.json"),
        args.runs[0],
        args.entry,
        args.title,
        args.description,
        args.link,
        args.role,
        args.setting,
    )
    if not args.no_render:
        render(root)
    print(
        f"{target} is run {len(entry.runs)} of entry {entry.name} "
        f"({root / 'entries' / (entry.name + '.json')}); "
        f"{'not rendered' if args.no_render else 'rendered ' + str(root)}. Open a pull request "
        "with the results file, the manifest and the regenerated pages."
    )
    return 0


def _add_verify_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "verify RUN.json: replay its episodes; exit 0 exact or reproduced, 1 mismatch, not "
        "reproduced or refused, 3 not verifiable here"
    )
    group.add_argument(
        "--episodes",
        type=int,
        default=EPISODES_PER_TASK,
        metavar="K",
        help=f"episodes per task to play again at least (default {EPISODES_PER_TASK}, the "
        "designed count: leaderboard/verification/README.md), in whole recorded batches "
        "chosen at random",
    )
    group.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the seed that chooses the batches (default: a random one, printed)",
    )
    group.add_argument(
        "--margin",
        type=float,
        default=MARGIN,
        metavar="POINTS",
        help=f"on another CPU: the Tasks-avg difference the equivalence test allows (default "
        f"{MARGIN:g}, the designed margin)",
    )
    group.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="the recorded weights at a given path (held to the recorded hash)",
    )
    group.add_argument(
        "--weights-dir",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="a folder to find the recorded weights in by SHA-256 (repeatable), beside the "
        "checkout's policies/weights/ and $CORTEXMT_HOME/weights/",
    )
    group.add_argument(
        "--agent-path",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="a folder an agent recorded by import path (package.module:Class) imports from "
        "(repeatable)",
    )
    group.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes replaying batches at once (default 1), each at the run's recorded "
        "threads, so the episodes are the same however many",
    )
    group.add_argument(
        "--record",
        action="store_true",
        help="keep the verdict as a new file in <root>/verification/records/<agent>/ (RUN.json "
        "must be one of <root>/submissions/)",
    )


def _verify(path: Path, root: Path, args: argparse.Namespace) -> int:
    """Prints the verification and its verdict; with ``--record`` writes the verdict record.
    The exit code is the verdict's (:data:`cortexmt.verify.EXIT_CODES`); 1 on a refusal."""
    for folder in (*args.weights_dir, *args.agent_path):
        if not folder.is_dir():
            print(f"cortexmt-leaderboard verify: {folder}: no such folder", file=sys.stderr)
            return 1
    try:
        results_file = results_name(root, path) if args.record else None
        before = sha256_bytes(path) if args.record else None
        start = time.monotonic()
        verification = verify(
            path,
            read_json(root / "schema.json"),
            args.episodes,
            args.seed,
            args.checkpoint,
            workers=args.workers,
            margin=args.margin,
            weights_dirs=args.weights_dir,
            agent_path=args.agent_path,
        )
        wall = time.monotonic() - start
    except (VerifyError, ValueError) as error:
        print(f"cortexmt-leaderboard verify: refused: {error}", file=sys.stderr)
        return 1
    print(verification.report())
    if results_file is not None:
        if sha256_bytes(path) != before:
            print(
                f"cortexmt-leaderboard verify: {path} changed while verified: no record",
                file=sys.stderr,
            )
            return 1
        command = _verify_command(path, args, verification.seed)
        record = verification.record(results_file, before, command, wall)
        print(f"record: {write_record(root, record)}")
    return EXIT_CODES[verification.verdict]


def _verify_command(path: Path, args: argparse.Namespace, seed: int) -> str:
    """The verify command as a record keeps it: every setting given, the drawn seed included,
    so that the same batches are replayed again."""
    words = ["cortexmt-leaderboard", "verify", str(path), "--episodes", str(args.episodes)]
    words += ["--seed", str(seed), "--margin", f"{args.margin:g}", "--workers", str(args.workers)]
    if args.checkpoint is not None:
        words += ["--checkpoint", str(args.checkpoint)]
    for option, folders in (("--weights-dir", args.weights_dir), ("--agent-path", args.agent_path)):
        for folder in folders:
            words += [option, str(folder)]
    if args.root is not None:
        words += ["--root", str(args.root)]
    return shlex.join([*words, "--record"])


if __name__ == "__main__":
    raise SystemExit(main())
